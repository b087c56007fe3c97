"""Studies: lists of cases, a result cache, and parallel execution.

A :class:`Case` is one run: model name, parameters, drive, end time and settings. Its
:meth:`Case.key` hashes everything that determines the result (including the package and
Exudyn versions), and the :class:`ResultCache` stores each finished result under that key with
an atomic write, so a re-run computes only what is missing and an interrupted study resumes
where it stopped. A cached file is used only for the case stored in it, and nothing in the
cache is ever unpickled. :func:`run_cases` executes the missing cases on local processes or,
given a scheduler address, on a Dask distributed cluster, with a progress bar; failures,
including a worker process that dies, are collected and the other cases still finish.
Workers end with the runner, however it ends (SIGKILL included); SIGINT and SIGTERM stop a
run at once and keep what has finished.

A study definition is data, ``studies/NAME.toml`` (groups of cases), plus a small script
``studies/NAME.py`` with ``report(run, out_dir)`` that turns the results into figures and
tables. The runner looks models up by name in the registry and never branches on them.
"""

from __future__ import annotations

import ctypes
import dataclasses
import hashlib
import importlib.util
import itertools
import json
import logging
import math
import multiprocessing
import multiprocessing.connection
import os
import re
import signal
import sys
import tempfile
import threading
import time
import tomllib
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

from .. import _checks
# results and CMS bases share one folder, by one rule
from .._files import default_cache_dir, write_csv, write_text
from ..drives import BangBang, Drive, drive_from_dict
from ..params import LinkParams, package_data_dir
from ..models.registry import MODELS, get_model, simulate
from ..results import (ResultFileError, SimulationResult, ValidityWarning,
                      load_result_and_metadata, package_versions)
from ..checks.validity import CHECK_NAMES

__all__ = ["Case", "ResultCache", "RunReport", "run_cases", "Study", "load_study",
           "load_study_file",
           "available_studies", "default_cache_dir", "usable_cores", "StudyError",
           "SchedulerLost",
           "StudyInterrupted", "markdown_table", "report_progress", "report_step",
           "record_timing", "record_result_timing", "timings_frame", "write_timings",
           "write_csv", "write_text"]

_log = logging.getLogger(__name__)


class StudyError(RuntimeError):
    """The study cannot run as asked (cache folder, Dask scheduler); the message names what
    and says what to change. Raised before any case is simulated."""


class StudyInterrupted(KeyboardInterrupt):
    """The run was stopped by SIGTERM; finished cases are cached (Ctrl-C raises a plain
    KeyboardInterrupt, with the same clean-up).

    Attributes
    ----------
    signum : int
        The signal's number (``128 + signum`` is the conventional exit status).
    """

    def __init__(self, signum: int):
        super().__init__(f"stopped by {signal.Signals(signum).name}")
        self.signum = signum


@dataclass(frozen=True)
class Case:
    """One simulation of a study.

    Parameters
    ----------
    model : str
        Registry name.
    params : LinkParams
    drive : Drive
        Must be rebuildable from its ``to_dict()`` (not a ``CallableMotion``).
    t_end : float
        End time [s].
    settings : tuple of (name, value)
        Changes to the model's default settings (a dict is accepted and frozen).
    group : str
        The figure or table the case belongs to.
    tags : tuple of (name, value)
        What varies within the group (e.g. ``(("payload_mass", 0.05),)``), for labels.
    expected_failure : str
        The check the study expects to fail this run (``stats["failed_check"]``, see
        :func:`flm_exu.checks.validity.finalize`: "stiffening", "divergence", ...), empty if it
        should succeed. Not part of the key: it is what the study expects, not what
        determines the result. See :class:`RunReport` for how it is judged.
    """

    model: str
    params: LinkParams
    drive: Drive = field(default_factory=BangBang)
    t_end: float = 1.0
    settings: tuple = ()
    group: str = ""
    tags: tuple = ()
    expected_failure: str = ""

    def __post_init__(self) -> None:
        get_model(self.model)
        _check_drive(self.drive)
        _checks.real("Case", "t_end", self.t_end, low=0.0, low_open=True, unit="s")
        if isinstance(self.settings, dict):
            object.__setattr__(self, "settings", tuple(sorted(self.settings.items())))
        if isinstance(self.tags, dict):
            object.__setattr__(self, "tags", tuple(self.tags.items()))
        if self.expected_failure and self.expected_failure not in CHECK_NAMES:
            raise ValueError(f"Case.expected_failure {self.expected_failure!r} is not a "
                             f"check; valid: {', '.join(CHECK_NAMES)}")

    @property
    def settings_dict(self) -> dict:
        return dict(self.settings)

    def payload(self) -> dict:
        """Everything that determines the result, as JSON data: model, params, drive, t_end,
        full settings (defaults included) and the flm_exu and Exudyn versions. The cache key
        hashes it and a cached file stores it, so that a file is used only for its own case."""
        full_settings = dataclasses.asdict(get_model(self.model).make_settings(self.settings_dict))
        versions = package_versions()
        payload = {"model": self.model, "params": self.params.to_dict(),
                   "drive": self.drive.to_dict(), "t_end": self.t_end,
                   "settings": full_settings,
                   "versions": {k: versions[k] for k in ("flm_exu", "exudyn")}}
        # through JSON once, so that it compares equal to what a file gives back
        return json.loads(json.dumps(payload, sort_keys=True, default=str))

    def key(self) -> str:
        """Hash of everything that determines the result (see :meth:`payload`)."""
        text = json.dumps(self.payload(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:24]

    def label(self) -> str:
        tags = ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                         for k, v in self.tags)
        return f"{self.group}:{self.model}" + (f"[{tags}]" if tags else "")

    def run(self) -> SimulationResult:
        # the runner reports failed cases itself (and a study may expect them)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ValidityWarning)
            return simulate(self.model, self.params, self.drive, self.t_end,
                            self.settings_dict)


def _check_drive(drive: Any) -> None:
    """A case's drive must be plain data that :func:`drive_from_dict` rebuilds exactly: the
    cache key and the stored metadata are made from ``to_dict()``, and a drive that holds
    code (``CallableMotion``, a feedback law) would share one key among different inputs."""
    if not isinstance(drive, Drive):
        raise TypeError(f"Case.drive must be a Drive, got {type(drive).__name__}")
    try:
        rebuilt = drive_from_dict(drive.to_dict())
    except Exception:           # whatever stops the rebuild, the drive is not data
        rebuilt = None
    if type(rebuilt) is not type(drive) or rebuilt != drive:
        raise TypeError(
            f"Case.drive: a {type(drive).__name__} cannot be rebuilt from its to_dict() "
            f"({drive.to_dict()!r}), so its cached result could be mistaken for another "
            "input's. In a study use a drive made of data: BangBang, TabulatedTorque "
            "(sample a torque history into it) or SpinUp; for any other drive call "
            "flm_exu.simulate directly (no cache).")


class ResultCache:
    """Finished results on disk, one ``.npz`` per case key (atomic writes).

    A file is used only if it reads back as a valid result whose stored case (model,
    parameters, drive, end time, settings, versions) is the case asked for; anything else is a
    miss, and the file is left alone until :meth:`save` replaces it atomically (a file that
    cannot be read now, e.g. another user's, is never deleted). Nothing is unpickled.
    """

    def __init__(self, folder: str | os.PathLike | None = None):
        self.folder = Path(folder) if folder is not None else default_cache_dir() / "results"

    def path(self, key: str) -> Path:
        return self.folder / f"{key}.npz"

    def load(self, key: str, case: Case | None = None) -> SimulationResult | None:
        """The stored result, or None if missing, unreadable or (given ``case``) another
        case's; see :meth:`lookup` for the reason."""
        return self.lookup(key, case)[0]

    def lookup(self, key: str, case: Case | None = None) -> tuple[SimulationResult | None, str]:
        """``(result, "")``, or ``(None, reason)``: reason is empty for a plain miss (no file)
        and otherwise says why the file was not used."""
        path = self.path(key)
        try:
            if not path.is_file():
                return None, ""
            result, meta = load_result_and_metadata(path)
        except ResultFileError as exc:
            return None, str(exc)
        except OSError as exc:
            return None, f"{path}: cannot be read ({exc.strerror or exc})"
        if case is not None:
            stored = (meta.get("annotations") or {}).get("case")
            if not isinstance(stored, dict):
                return None, f"{path}: written without its case (not by this runner)"
            want = case.payload()
            differ = sorted(k for k in set(want) | set(stored) if stored.get(k) != want.get(k))
            if differ:
                return None, (f"{path}: holds another case's result ({', '.join(differ)} "
                              "differ): copied or renamed?")
            # and the result itself must be what its stored case says
            versions = {k: result.versions.get(k) for k in want["versions"]}
            own = {"model": result.model, "drive": result.drive, "settings": result.settings,
                   "params": result.params.to_dict() if result.params else None,
                   "versions": versions}
            own = json.loads(json.dumps(own, sort_keys=True, default=str))
            differ = sorted(k for k in own if own[k] != want[k])
            if differ:
                return None, (f"{path}: its result does not match its stored case "
                              f"({', '.join(differ)} differ)")
            end = float(result.t[-1]) if len(result.t) else -1.0
            if result.success and abs(end - case.t_end) > 1e-9 * max(1.0, case.t_end):
                # a run that succeeded reached its end time: this one says success but stops
                return None, (f"{path}: says success but ends at t = {end:g} s, not at its "
                              f"case's t_end = {case.t_end:g} s")
        return result, ""

    def save(self, key: str, result: SimulationResult, case: Case | None = None) -> Path:
        """Store ``result`` under ``key``, with ``case``'s payload (checked on load)."""
        self.folder.mkdir(parents=True, exist_ok=True)
        annotations = {"case": case.payload()} if case is not None else None
        return result.save(self.path(key), annotations=annotations)

    def check_writable(self) -> None:
        """Raise :class:`StudyError` unless results can be stored here (the folder is made
        if missing). :func:`run_cases` calls it before simulating anything."""
        folder = self.folder
        try:
            if folder.exists() and not folder.is_dir():
                raise NotADirectoryError(0, "it is a file, not a folder")
            folder.mkdir(parents=True, exist_ok=True)
            fd, probe = tempfile.mkstemp(dir=folder, prefix=".write_test.", suffix=".tmp")
            os.close(fd)
            os.unlink(probe)
        except OSError as exc:
            raise StudyError(
                f"result cache folder {str(folder)!r} cannot be written "
                f"({exc.strerror or exc}); give a writable folder with --cache or "
                "$FLM_EXU_CACHE") from None


@dataclass
class RunReport:
    """What :func:`run_cases` did."""

    cases: list
    results: dict                      # key -> SimulationResult (computed or cached)
    computed: list = field(default_factory=list)
    cached: list = field(default_factory=list)
    failures: list = field(default_factory=list)   # (case, message)
    wall_time: float = 0.0
    notes: list = field(default_factory=list)      # str: caps applied, cache files not used
    in_workers: list = field(default_factory=list)  # keys computed in worker processes
    workers_started: int = 0                        # worker processes started
    prepared_in_workers: int = 0    # one-off preparations (CMS bases) made by workers

    def result(self, case: Case) -> SimulationResult | None:
        return self.results.get(case.key())

    def select(self, group: str | None = None, model: str | None = None, **tags) -> list:
        """(case, result) pairs of a group/model/tag selection, in case order."""
        out = []
        for case in self.cases:
            if group is not None and case.group != group:
                continue
            if model is not None and case.model != model:
                continue
            if any(dict(case.tags).get(k) != v for k, v in tags.items()):
                continue
            result = self.results.get(case.key())
            if result is not None:
                out.append((case, result))
        return out

    # ------------------------------------------------------------- expected failures
    def _expected_check(self, case: Case) -> str:
        """The check a case's key is expected to fail ("" if none): any of the cases that
        share the key may declare it."""
        key = case.key()
        return next((c.expected_failure for c in self.cases
                     if c.expected_failure and c.key() == key), "")

    def _failed_check(self, case: Case) -> str | None:
        result = self.results.get(case.key())
        if result is None:
            return None          # an exception or a dead worker: no check decided
        return result.stats.get("failed_check") or "solver"

    @property
    def expected_failures(self) -> list:
        """(case, check, message) of each failure the study expects, by the check it expects
        (:attr:`Case.expected_failure`): these leave the study successful."""
        out = []
        for case, message in self.failures:
            check = self._expected_check(case)
            if check and self._failed_check(case) == check:
                out.append((case, check, message))
        return out

    @property
    def unexpected_failures(self) -> list:
        """(case, message) of each failure the study does not expect (or expects from
        another check): these fail the study."""
        expected = {case.key() for case, _, _ in self.expected_failures}
        return [(case, message) for case, message in self.failures
                if case.key() not in expected]

    @property
    def missing_failures(self) -> list:
        """(case, check) of each run expected to fail that succeeded: the model's checks
        changed, or the study's declaration is out of date; these fail the study."""
        out, seen = [], set()
        for case in self.cases:
            key = case.key()
            if key in seen or not case.expected_failure:
                continue
            seen.add(key)
            result = self.results.get(key)
            if result is not None and result.success:
                out.append((case, case.expected_failure))
        return out

    @property
    def ok(self) -> bool:
        """Every run as the study expects: no unexpected failure, no expected one missing."""
        return not self.unexpected_failures and not self.missing_failures

    @property
    def distinct(self) -> int:
        """Distinct runs among :attr:`cases` (several figures may share one)."""
        return len({case.key() for case in self.cases})

    def summary(self, failure_log: str | os.PathLike | None = None) -> str:
        """What was run, one line, then one line per failure: an expected one as
        ``expected: LABEL: its CHECK check failed ...``, an unexpected one as ``FAILED
        LABEL: ...`` with the message's first clause (``failure_log``: where the full
        messages are), an expected failure that did not occur as ``NOT FAILED ...``."""
        shared = len(self.cases) - self.distinct
        failed = len(self.failures)
        expected = self.expected_failures
        head = f"{len(self.cases)} cases"
        if shared:
            head += (f" ({shared} shared by several figures or tables), {self.distinct} "
                     f"distinct")
        head += (f": {len(self.computed)} computed, {len(self.cached)} from cache, "
                 f"{failed} failed")
        if expected:
            head += (" as expected" if len(expected) == failed
                     else f" ({len(expected)} as expected)")
        lines = [head + f" ({self.wall_time:.1f} s)"]
        if self.workers_started:
            lines[0] += (f"; {len(self.in_workers)} of them computed in "
                         f"{self.workers_started} worker process"
                         f"{'es' if self.workers_started > 1 else ''}")
        if self.prepared_in_workers:
            lines[0] += f"; {self.prepared_in_workers} one-off preparations made there"
        for case, check, message in expected:
            lines.append(f"  expected: {case.label()}: {_check_phrase(check, message)}")
        for case, message in self.unexpected_failures:
            want = self._expected_check(case)
            why = (f" (expected to fail its {want} check; "
                   f"{_check_phrase(self._failed_check(case), '') or 'an error stopped it'})"
                   if want else "")
            lines.append(f"  FAILED {case.label()}{why}: {_first_clause(message)}")
        for case, check in self.missing_failures:
            lines.append(f"  NOT FAILED {case.label()}: expected to fail its {check} check, "
                         "it passed (the model's checks changed, or the study's "
                         "[[expected_failures]] are out of date)")
        if self.unexpected_failures and failure_log is not None:
            lines.append(f"  full messages: {failure_log}")
        lines += [f"  note: {note}" for note in self.notes]
        return "\n".join(lines)

    def failure_text(self) -> str:
        """Every failure with its full message, one paragraph each (expected ones marked)."""
        expected = {case.key() for case, _, _ in self.expected_failures}
        return "\n\n".join(f"{'expected' if case.key() in expected else 'FAILED'} "
                            f"{case.label()}:\n{message}" for case, message in self.failures
                            ) + ("\n" if self.failures else "")


#: longest first clause of a failure's message in :meth:`RunReport.summary` [characters]
_CLAUSE = 240


def _first_clause(message: str) -> str:
    """A failure's message up to its first "; " (what failed, not the advice), at most
    ``_CLAUSE`` characters."""
    text = " ".join(str(message).split()).split("; ")[0]
    return text if len(text) <= _CLAUSE else text[:_CLAUSE - 1].rstrip() + "…"


def _check_phrase(check: str | None, message: str) -> str:
    """'its stiffening check failed from t = 5.36 s' (the time from the message, if any)."""
    if not check:
        return ""
    import re

    when = re.search(r"from t = ([0-9.eE+-]+) s on", message) or re.search(
        r"at t = ([0-9.eE+-]+) s", message)
    what = "the solver failed" if check == "solver" else f"its {check} check failed"
    return what + (f" from t = {when.group(1)} s" if when else "")


def _run_one(case: Case) -> tuple[SimulationResult | None, str]:
    """Run one case; never raises (the message of an exception is returned instead)."""
    try:
        return case.run(), ""
    except Exception as exc:  # a case's failure must not stop the others
        return None, f"{type(exc).__name__}: {exc}"


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity where the system tells it)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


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
        idle cores for dear cases worth more than their start (see ``_WORKER_PAYS``). With
        an idle core, the models' one-off preparations (the CMS bases, by the model modules'
        ``preparation`` / ``prepare`` hooks) worth more than that go to one worker started
        at once, the dearest group first, while this process runs the other cases and
        takes the cheapest groups itself when nothing else is left (see ``_PREPARE``).
        Measured, ``flm-study run paper`` (48 cases, 36 to compute), 2 shared cores under a
        load average of 3.5-9, best of 2 interleaved rounds, wall [CPU] s: from empty result,
        basis and numba caches ``--jobs 1`` 25.0 [22.6], ``--jobs 2`` 27.8 [29.4], default
        28.4 [25.1] (it started no worker: the same work as ``--jobs 1``); with a warm numba
        cache 21.9 [21.5], 25.5 [30.7] and 24.7 [20.4]. Before this rule (same
        rounds) ``--jobs 1`` took 33.6 [32.1] and ``--jobs 2`` 39.5 [49.4]: each worker
        compiled numba again. A worker forced on the paper study under that load made it
        1.5-1.7x slower, hence the idle-core rule (see the comment above ``_run_adaptive``).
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
    global _run_start_cpu
    start, _run_start_cpu = time.perf_counter(), _cpu_sample()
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
                _run_adaptive(todo, finish, bar, n_workers - 1, report, cores)
            elif n_workers <= 1:
                for key, case in todo.items():
                    finish(key, *_run_one(case))
                    bar.update(1)
            else:
                _run_pool(todo, finish, bar, n_workers)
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


# ------------------------------------------------------------------------------ Dask
def _run_dask(todo, finish, bar, address, connect_timeout, worker_timeout) -> None:
    from dask.distributed import Client, as_completed

    try:
        client = Client(address, timeout=connect_timeout)
    except Exception as exc:    # refused, timed out, malformed address: all the same to a user
        raise StudyError(f"cannot connect to the Dask scheduler at {address!r} within "
                         f"{connect_timeout:g} s ({type(exc).__name__}: {exc}); is it running "
                         "and is the address right?") from None
    try:
        try:
            client.wait_for_workers(1, timeout=worker_timeout)
        except (TimeoutError, OSError) as exc:
            raise StudyError(f"the Dask scheduler at {address!r} has no worker (waited "
                             f"{worker_timeout:g} s); start one with `dask worker {address}`"
                             ) from exc
        futures = {client.submit(_run_one, case, pure=False): key for key, case in todo.items()}
        done = 0
        try:
            # a lost scheduler is said once, below: not as distributed's tracebacks
            with _quiet_distributed():
                for future in as_completed(futures):
                    try:
                        result, message = future.result()
                    except Exception as exc:   # e.g. KilledWorker: the case fails, not the study
                        if _scheduler_lost(client, exc):
                            raise SchedulerLost(
                                f"the Dask scheduler at {address!r} was lost at "
                                f"{time.strftime('%H:%M:%S')}, after {done} of {len(futures)} "
                                f"cases ({type(exc).__name__}); the finished ones are cached: "
                                f"run again to compute the rest") from None
                        result, message = None, f"Dask: {type(exc).__name__}: {exc}"
                    finish(futures[future], result, message)
                    done += 1
                    bar.update(1)
        except BaseException:
            with _quiet_distributed():
                try:
                    client.cancel(list(futures))
                except Exception:   # noqa: BLE001 - the scheduler may be gone
                    pass
            raise
    finally:
        with _quiet_distributed():
            client.close(timeout=2)


class SchedulerLost(StudyError):
    """The Dask scheduler went away during a run: the finished results are kept (cached),
    the report is not drawn from a partial run, and the CLI exits with status 4."""


@contextmanager
def _quiet_distributed():
    """distributed's loggers say nothing below CRITICAL for the duration (a lost scheduler
    printed 86 lines of connection tracebacks)."""
    # distributed's configuration gives its sub-loggers levels of their own
    names = [name for name in list(logging.root.manager.loggerDict)
             if name.split(".")[0] in ("distributed", "tornado", "asyncio")]
    loggers = [logging.getLogger(name) for name in {"distributed", "tornado", "asyncio",
                                                     *names}]
    levels = [logger.level for logger in loggers]
    for logger in loggers:
        logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        for logger, level in zip(loggers, levels):
            logger.setLevel(level)


def _scheduler_lost(client, exc: BaseException) -> bool:
    """Whether a future's error means the scheduler is gone, not that its case failed."""
    if "scheduler-connection-lost" in str(exc) or "connection-lost" in repr(exc):
        return True
    if type(exc).__name__ in ("FutureCancelledError", "CancelledError"):
        return getattr(client, "status", "running") != "running"
    return False


# ------------------------------------------------------------------- local process pool
# Not concurrent.futures.ProcessPoolExecutor: one dead worker breaks its whole pool
# (BrokenProcessPool) without saying which case it ran, and its workers outlive a killed
# parent. Here each worker has its own pipe and runs one case at a time, so a death is
# pinned on exactly one case; workers die with the parent (PR_SET_PDEATHSIG on Linux, and a
# thread that watches the parent everywhere).

def _worker_main(conn) -> None:
    """Entry of a worker process: run the cases sent over ``conn`` until told to stop."""
    _die_with_parent()
    # Ctrl-C in a terminal reaches the whole process group: the parent decides, not us
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        key, case = task
        reply = (key, *_run_one(case))
        try:
            conn.send(reply)
        except (EOFError, OSError):
            return
        except Exception as exc:       # the result itself could not be pickled
            conn.send((key, None, f"the result could not be sent back: {exc}"))


def _parent_death_signal(signum: int = signal.SIGKILL) -> bool:
    """Ask the kernel to send ``signum`` to this process when its parent dies, even inside
    compiled code (Linux ``prctl(PR_SET_PDEATHSIG)``); False where that is not available.
    The caller checks ``os.getppid()`` afterwards: a parent that died before the call is
    not caught by it. Used by the runner's workers and by the paper report's forked
    drawing process."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(1, int(signum), 0, 0, 0) == 0        # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return False


def _die_with_parent() -> None:
    parent = multiprocessing.parent_process()
    _parent_death_signal(signal.SIGKILL)
    if parent is None:
        return
    if os.getppid() != parent.pid:     # the parent died before we got here
        os._exit(1)

    def watch(sentinel) -> None:
        multiprocessing.connection.wait([sentinel])  # ready when the parent has exited
        os._exit(1)

    threading.Thread(target=watch, args=(parent.sentinel,), daemon=True,
                     name="flm_exu-parent-watch").start()


class _Worker:
    def __init__(self, context):
        ours, theirs = context.Pipe(duplex=True)
        self.process = context.Process(target=_worker_main, args=(theirs,), daemon=True,
                                       name="flm_exu-worker")
        self.process.start()
        theirs.close()
        self.conn = ours
        self.key: str | None = None

    def give(self, key: str, case: Case) -> None:
        self.key = key
        _log.debug("worker pid=%d runs case %s [%s]", self.process.pid, key, case.label())
        self.conn.send((key, case))

    def receive(self):
        """The (key, result, message) the worker sent, or None if it died running its case
        (then it is killed, should it still hang on)."""
        got = None
        try:
            if self.conn.poll():     # a worker may send its result and then die
                got = self.conn.recv()
        except (EOFError, OSError):
            pass
        if got is None and self.process.is_alive():
            self.process.kill()
        return got

    def exited(self, ready: set) -> bool:
        """Whether the process has ended (its sentinel among ``ready``, or not alive)."""
        return self.process.sentinel in ready or not self.process.is_alive()

    def death_message(self) -> str:
        self.process.join(timeout=1.0)
        code = self.process.exitcode
        if code is not None and code < 0:
            try:
                how = f"killed by signal {signal.Signals(-code).name}"
            except ValueError:
                how = f"killed by signal {-code}"
        else:
            how = f"exit code {code}"
        return (f"worker process {self.process.pid} died ({how}) while running this case; "
                "an out-of-memory kill or a crash in compiled code looks like this")


# The default (jobs=None) on a machine of 2 or more cores. A worker costs 1-2 s to start
# (interpreter, numpy, scipy, numba, Exudyn, NGsolve), compiles the AMM's numba kernels again
# unless the parent has already written them to numba's cache, and rebuilds what the parent
# keeps in memory (CMS meshes and FE imports shared by several bases); AMM cases take
# milliseconds once compiled. So the parent runs the cases itself, first of all the first case
# of each model (imports, numba compile, first basis: the warm-up) and a second one that
# starts the model's cost per case (the mean of its warm runs here). A worker is started only
# on an idle core (by the load average) and only when the work left in cases dearer than
# _LOCAL_CASE_MAX exceeds _WORKER_PAYS; it gets only those cases, from the back of the list,
# while the parent keeps working from the front. Measured on the paper study (2 shared
# cores, empty result and basis caches, warm numba cache, about 12 s of dear CMS work): at a
# load average of 3.6-4.9 (no idle core) one process took 25.6 and 19.6 s, a forced worker
# 37.8 and 33.7 s (it only split this process's share of the cores), hence the load rule.
# With a free core each: the runner used 16.4 s of CPU and the worker 8.7 s (its start and
# its own FE imports included) against 21-23 s for one process, so a worker is estimated to
# save about a quarter there (not measured in wall time: the machine was never idle).
_LOCAL_CASE_MAX = 0.25    # [s] a case this cheap (once warm) is never sent to a worker
_WORKER_PAYS = 5.0        # [s] of dear work left before a worker is started: about twice
                          # its start-up and cold imports (2.5 s of CPU)



def _cpu_sample() -> tuple[int, int] | None:
    """(idle, total) clock ticks of all CPUs since boot (``/proc/stat``, Linux), else None."""
    try:
        with open("/proc/stat") as fh:
            values = [int(v) for v in fh.readline().split()[1:9]]
    except (OSError, ValueError):
        return None
    if len(values) < 5:
        return None
    return values[3] + values[4], sum(values)          # idle + iowait; user ... steal


#: :func:`_cpu_sample` when the current :func:`run_cases` started (for :func:`_idle_cores`)
_run_start_cpu: tuple[int, int] | None = None
#: fewest clock ticks (all CPUs) between that sample and the decision for it to count
_MIN_TICKS = 50


def _idle_cores(cores: int) -> int:
    """Cores besides this process's own that nobody uses now, at most cores - 1.

    On Linux by what the CPUs did since the run started (``/proc/stat``, about a second of
    imports, cache look-ups and preparations, while this process kept one core busy):
    ``floor(idle share x cores + 0.25)``, so a core counts as idle when at least 3/4 of it
    was. Otherwise (or over fewer than ``_MIN_TICKS`` ticks) by the 1-minute load average
    (which may count this process too): ``floor(cores - load - 0.5)``; a machine with one
    other busy process (load 1.3 on 2 cores) has none. The load average lags by a minute: on
    a machine that has just become idle (load 0.6-1 after a finished run) it finds no idle
    core, the sample does."""
    now, start = _cpu_sample(), _run_start_cpu
    if now is not None and start is not None and now[1] - start[1] >= _MIN_TICKS:
        share = (now[0] - start[0]) / (now[1] - start[1])
        return max(0, min(cores - 1, math.floor(share * cores + 0.25)))
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):      # not on this system: assume idle
        return cores - 1
    return max(0, min(cores - 1, math.floor(cores - load - 0.5)))


# One-off preparations. A model module may offer two hooks (the runner calls them by name and
# never branches on the model): ``preparation(params, settings)`` -> None, or a dict with the
# ``key`` of a one-off piece of work the case needs (CMS: its mode basis, built into the basis
# cache), the ``group`` of pieces that share work (CMS: one mesh and FE import) and a rough
# ``cost`` [s]; ``prepare(params, settings)`` does it. The default run starts one worker at
# once for them when they pay (_WORKER_PAYS of work, an idle core): it prepares whole groups,
# the dearest first, and its imports are only the model's (no numba: it runs no case), while
# this process runs the cases that need no preparation and takes the cheapest groups itself
# when nothing else is left. A case whose group the worker has is run here once it is done
# (its basis then comes from the cache in 20 ms). Measured on the paper study from empty
# caches (12 bases, 6 groups), with the worker forced on a machine without an idle core (load
# 3.6; CPU times inflated by it): this process used 17.1 s of CPU instead of 26.4 s with one
# job, the worker 13.5 s (its start and imports included), wall 31.7 against 31.0 s (no core
# to gain, hence the idle-core rule). On an idle machine the expected wall time is the
# larger of the two shares; `python benchmarks/bench_study.py --part cold` measures it.
_PREPARE = "prepare:"     # key prefix of a worker's preparation task


@dataclass
class _Group:
    """Pieces of one-off work of one model that share work, and who does them."""

    model: str
    items: dict                       # piece key -> (cost, params, settings)
    cost: float                       # estimate, the dearest piece [s]
    owner: str | None = None          # None, "here" or "worker"
    done: bool = False

    def task(self) -> "_Prepare":
        """The pieces, dearest first (a CMS basis of more modes first: fewer reuse its
        eigensolution)."""
        items = sorted(self.items.values(), key=lambda item: -item[0])
        return _Prepare(self.model, tuple((params, settings) for _, params, settings in items))


@dataclass(frozen=True)
class _Prepare:
    """A worker's task: ``prepare`` each (params, settings) of one group."""

    model: str
    items: tuple

    def label(self) -> str:
        return f"prepare {len(self.items)} for {self.model}"

    def run(self) -> None:
        model = get_model(self.model).load()
        for params, settings in self.items:
            model.prepare(params, settings)


def _preparations(todo: dict) -> tuple[dict, dict]:
    """The groups of one-off work the cases need (by the models' ``preparation`` hooks), and
    the group of each case key that needs one."""
    groups: dict[str, _Group] = {}
    group_of: dict[str, str] = {}
    for key, case in todo.items():
        entry = get_model(case.model)
        try:
            settings = entry.make_settings(case.settings_dict)
            piece = entry.load().preparation(case.params, settings)
        except Exception:          # the case fails with its own message when it runs
            continue
        if piece is None:
            continue
        gid = f"{case.model}:{piece['group']}"
        group = groups.setdefault(gid, _Group(case.model, {}, 0.0))
        group.items.setdefault(piece["key"], (float(piece["cost"]), case.params, settings))
        group.cost = max(group.cost, float(piece["cost"]))
        group_of[key] = gid
    return groups, group_of


def _run_adaptive(todo: dict, finish, bar, max_workers: int, report: RunReport,
                  cores: int) -> None:
    """Run the cases in this process and start up to ``max_workers`` workers where they pay.

    See the comments above for the rules. A worker that dies fails only its case (as in
    :func:`_run_pool`); its other cases are run by the parent or a new worker; a preparation
    it did not finish is made here when its cases run.
    """
    context = multiprocessing.get_context("spawn")
    pending = list(todo.items())
    runs: dict[str, int] = {}          # model -> cases run in this process
    warm: dict[str, list] = {}         # model -> wall times of its warm cases here [s]
    cost: dict[str, float] = {}        # model -> their mean [s]
    workers: list[_Worker] = []
    groups, group_of = _preparations(todo)    # imports the models (needed anyway)
    allowed = min(max_workers, _idle_cores(cores))   # before ours add to the load
    if not allowed:
        groups, group_of = {}, {}
    preparers: set = set()             # workers that have prepared and run no case yet

    def dear(case: Case) -> bool:
        return cost.get(case.model, 0.0) > _LOCAL_CASE_MAX

    def waiting(key: str) -> bool:
        """The case needs a preparation the worker has not finished."""
        group = groups.get(group_of.get(key, ""))
        return group is not None and group.owner == "worker" and not group.done

    def unclaimed(key: str) -> bool:
        group = groups.get(group_of.get(key, ""))
        return group is not None and group.owner is None

    def next_here() -> int | None:
        """Index of the case the parent runs next: among those that need no preparation
        left to anyone else, a model's first and second case (warm-up and cost), then the
        cheap ones, then the dear ones from the front; then a case of the cheapest group no
        one has taken (this process takes it); None if every case left waits for a
        worker."""
        ready = [(i, c) for i, (k, c) in enumerate(pending)
                 if not waiting(k) and not unclaimed(k)]
        for wanted in (lambda c: runs.get(c.model, 0) < 2, lambda c: not dear(c)):
            for i, case in ready:
                if wanted(case):
                    return i
        if ready:
            return ready[0][0]
        free = [(groups[group_of[k]].cost, i) for i, (k, _) in enumerate(pending)
                if unclaimed(k)]
        if free:
            i = min(free)[1]
            groups[group_of[pending[i][0]]].owner = "here"
            return i
        return None

    def give_prepare(worker: _Worker) -> bool:
        """Give the worker the dearest group no one has taken; False if there is none."""
        free = [(g.cost, gid) for gid, g in groups.items() if g.owner is None]
        if not free:
            return False
        gid = max(free)[1]
        group = groups[gid]
        group.owner = "worker"
        try:
            worker.give(_PREPARE + gid, group.task())
        except (BrokenPipeError, EOFError, OSError):   # died before reading it
            group.done = True                          # its cases prepare it here
            drop(worker)
        return True

    def give_dear(worker: _Worker) -> None:
        worker.key = None
        if give_prepare(worker):
            return
        if worker in preparers and left_in_dear() <= _WORKER_PAYS:
            return     # idle: a case would import and compile its model there (numba)
        for i in range(len(pending) - 1, -1, -1):
            if dear(pending[i][1]) and not waiting(pending[i][0]):
                key, case = pending.pop(i)
                preparers.discard(worker)
                try:
                    worker.give(key, case)
                except (BrokenPipeError, EOFError, OSError):   # died before reading it
                    pending.insert(i, (key, case))
                    drop(worker)
                return

    def drop(worker: _Worker) -> None:
        workers.remove(worker)
        preparers.discard(worker)
        worker.conn.close()
        if worker.process.is_alive():
            worker.process.kill()

    def left_in_dear() -> float:
        return sum(cost[c.model] for _, c in pending if dear(c))

    def collect(worker: _Worker, ready: set) -> None:
        key, got = worker.key, worker.receive()
        if key.startswith(_PREPARE):
            groups[key[len(_PREPARE):]].done = True    # failed or not: the cases run here
            if got is None:
                _log.debug("worker pid=%d died preparing %s", worker.process.pid, key)
                drop(worker)
                return
            if got[2]:
                _log.debug("worker pid=%d failed preparing %s: %s", worker.process.pid,
                           key, got[2])
            else:
                report.prepared_in_workers += len(groups[key[len(_PREPARE):]].items)
        elif got is None:                # died while running its case
            finish(key, None, worker.death_message())
            bar.update(1)
            drop(worker)
            return
        else:
            if got[1] is not None:
                report.in_workers.append(got[0])
            finish(*got)
            bar.update(1)
        if worker.exited(ready):
            drop(worker)
        else:
            give_dear(worker)

    try:
        if allowed and sum(g.cost for g in groups.values()) > _WORKER_PAYS:
            workers.append(_Worker(context))      # at once: its start overlaps our work
            report.workers_started += 1
            preparers.add(workers[-1])
            give_prepare(workers[-1])
        while pending or any(w.key is not None for w in workers):
            for worker in list(workers):
                if worker.key is None:
                    give_dear(worker)
            while (len(workers) < allowed and left_in_dear() > _WORKER_PAYS
                   and sum(dear(c) for _, c in pending) > len(workers)):
                workers.append(_Worker(context))
                report.workers_started += 1
                give_dear(workers[-1])
            here = next_here() if pending else None
            busy = [w for w in workers if w.key is not None]
            waits = [w.conn for w in busy] + [w.process.sentinel for w in busy]
            if here is None and not waits:     # pragma: no cover - a group left unowned
                for group in groups.values():
                    group.done = True
                continue
            ready = set(multiprocessing.connection.wait(
                waits, timeout=0 if here is not None else None))
            for worker in busy:
                if worker.conn in ready or worker.process.sentinel in ready:
                    collect(worker, ready)
            if here is not None and not ready:
                key, case = pending.pop(here)
                group = groups.get(group_of.get(key, ""))
                if group is not None and not group.done:    # taken here: all of it now
                    group.done = True
                    try:
                        group.task().run()
                    except Exception as exc:     # the case itself reports what is wrong
                        _log.debug("preparing %s here failed: %s", group_of[key], exc)
                start = time.perf_counter()
                result, message = _run_one(case)
                runs[case.model] = runs.get(case.model, 0) + 1
                if runs[case.model] >= 2:      # the first one warmed the process up
                    warm.setdefault(case.model, []).append(time.perf_counter() - start)
                    cost[case.model] = sum(warm[case.model]) / len(warm[case.model])
                _log.debug("ran case %s [%s] here in %.3f s", key, case.label(),
                           time.perf_counter() - start)
                finish(key, result, message)
                bar.update(1)
        _stop_workers(workers, graceful=True)
    except BaseException as exc:
        _salvage_and_stop(workers, finish, exc)
        raise


def _salvage_and_stop(workers: list, finish, exc: BaseException) -> None:
    """After an interrupt, keep the results that already arrived; then stop every worker."""
    try:
        if isinstance(exc, KeyboardInterrupt):
            for worker in list(workers):
                try:
                    if (worker.key is not None and not worker.key.startswith(_PREPARE)
                            and worker.conn.poll(0)):
                        finish(*worker.conn.recv())
                except Exception:
                    pass
    finally:
        _stop_workers(workers, graceful=False)


def _run_pool(todo: dict, finish, bar, n_workers: int) -> None:
    # spawn: fresh interpreters, no inherited Exudyn or BLAS state
    context = multiprocessing.get_context("spawn")
    pending = list(todo.items())
    workers: list[_Worker] = []
    send_failures: dict[str, int] = {}

    def assign(worker: _Worker) -> None:
        """Give the worker the next case, or mark it idle."""
        worker.key = None
        if not pending:
            return
        key, case = pending.pop(0)
        try:
            worker.give(key, case)
        except (BrokenPipeError, EOFError, OSError):
            # it died before reading the case: the case never ran, so it goes back once
            send_failures[key] = send_failures.get(key, 0) + 1
            if send_failures[key] > 1:
                finish(key, None, worker.death_message())
                bar.update(1)
            else:
                pending.insert(0, (key, case))
            retire(worker)

    def retire(worker: _Worker) -> None:
        """Drop a dead worker; start another if cases are waiting."""
        workers.remove(worker)
        worker.conn.close()
        if pending:
            replacement = _Worker(context)
            workers.append(replacement)
            assign(replacement)

    def collect(worker: _Worker, ready: set) -> None:
        key, got = worker.key, worker.receive()
        if got is None:                # died while running its case
            message = worker.death_message()
            _log.debug("worker pid=%d died running case %s", worker.process.pid, key)
            finish(key, None, message)
            bar.update(1)
            retire(worker)
            return
        finish(*got)
        bar.update(1)
        if worker.exited(ready):
            retire(worker)
        else:
            assign(worker)

    try:
        for _ in range(min(n_workers, len(pending))):
            worker = _Worker(context)
            workers.append(worker)
            assign(worker)
        while any(w.key is not None for w in workers):
            busy = [w for w in workers if w.key is not None]
            ready = set(multiprocessing.connection.wait(
                [w.conn for w in busy] + [w.process.sentinel for w in busy]))
            for worker in busy:
                if worker.conn in ready or worker.process.sentinel in ready:
                    collect(worker, ready)
        _stop_workers(workers, graceful=True)
    except BaseException as exc:
        _salvage_and_stop(workers, finish, exc)   # Ctrl-C, SIGTERM, an error here: now
        raise


def _stop_workers(workers: list, graceful: bool) -> None:
    """Stop every worker: ask (graceful), else SIGTERM, then SIGKILL after 1 s."""
    for worker in workers:
        if graceful:
            try:
                worker.conn.send(None)
            except (OSError, EOFError):
                pass
        else:
            worker.process.terminate()
    deadline = time.monotonic() + (2.0 if graceful else 1.0)
    for worker in workers:
        worker.process.join(timeout=max(0.0, deadline - time.monotonic()))
        if worker.process.is_alive():
            worker.process.kill()
            worker.process.join(timeout=1.0)
        worker.conn.close()


def _progress_bar(total: int, enabled: bool):
    if not enabled or total == 0:   # tqdm.auto warns in a notebook without ipywidgets
        from tqdm import tqdm
    else:
        from tqdm.auto import tqdm

    return tqdm(total=total, disable=not enabled or total == 0, unit="case",
                desc="simulating", dynamic_ncols=True)


# ------------------------------------------------------------------ report progress
#: the report phase's progress: None (quiet) or (study name, start [perf_counter s])
_REPORT_PROGRESS: list = [None]


@contextmanager
def report_progress(study: str, enabled: bool = True):
    """While a study's report is written, :func:`report_step` prints its steps (one line
    each on stderr, like the run's progress bar; ``enabled`` False: nothing, as ``--quiet``)
    and a last line with the report's time. A forked drawing process inherits the setting."""
    previous = _REPORT_PROGRESS[0]
    _REPORT_PROGRESS[0] = (study, time.perf_counter()) if enabled else None
    try:
        yield
        report_step("done")
    finally:
        _REPORT_PROGRESS[0] = previous


def report_step(what: str) -> None:
    """One line on stderr, ``report paper [  3.2 s]: drawing 3/11 fig5_energy``, while
    :func:`report_progress` is on (else nothing): a report script calls it before each step
    that may take more than a moment."""
    state = _REPORT_PROGRESS[0]
    if state is None:
        return
    name, start = state
    try:
        print(f"report {name} [{time.perf_counter() - start:5.1f} s]: {what}",
              file=sys.stderr, flush=True)
    except (OSError, ValueError):        # stderr closed: progress is not worth a failure
        pass


# ------------------------------------------------------------------------- timings
#: file name of a study's run times in its output folder; not tracked by git (.gitignore):
#: they change from run to run, and the tracked report files must not
TIMINGS_FILE = "timings_{study}.csv"
_EXTRA_TIMINGS: list = []       # rows a report script adds (runs that are not cases)


def record_timing(label: str, what: str, wall_time: float, setup_time: float = 0.0,
                  simulated: float | None = None) -> None:
    """A timing the report script measured itself (a run that is no case, a linear plant),
    for :func:`write_timings`; ``simulated`` [s] gives a real-time factor."""
    _EXTRA_TIMINGS.append({"case": label, "model": what, "source": "report",
                           "wall time [s]": float(wall_time),
                           "setup time [s]": float(setup_time),
                           "real-time factor [-]": (float(simulated) / wall_time
                                                    if simulated and wall_time > 0
                                                    else float("nan"))})


def record_result_timing(label: str, result: SimulationResult) -> None:
    """:func:`record_timing` of a result the report script ran itself."""
    span = float(result.t[-1] - result.t[0]) if len(result.t) else None
    record_timing(label, result.model, result.wall_time, result.setup_time, span)


def timings_frame(run: "RunReport"):
    """One row per distinct case of ``run`` (in case order) and per :func:`record_timing`:
    case, model, source (computed, cache: the time is the run's that cached it), the run's
    own wall time [s] (solve and checks), its one-off setup time [s] (numba compilation,
    a CMS basis built; nan for results cached before it was recorded), real-time factor."""
    import pandas as pd

    rows, seen = [], set()
    computed = set(run.computed)
    for case in run.cases:
        key = case.key()
        result = run.results.get(key)
        if key in seen or result is None:
            continue
        seen.add(key)
        rows.append({"case": case.label(), "model": case.model,
                     "source": "computed" if key in computed else "cache",
                     "wall time [s]": float(result.wall_time),
                     "setup time [s]": float(result.setup_time),
                     "real-time factor [-]": float(result.real_time_factor)})
    rows += _EXTRA_TIMINGS
    columns = ["case", "model", "source", "wall time [s]", "setup time [s]",
               "real-time factor [-]"]
    return pd.DataFrame(rows, columns=columns)


def write_timings(run: "RunReport", out: str | os.PathLike, study: str) -> Path:
    """Write :func:`timings_frame` to ``out/timings_STUDY.csv`` (not tracked by git) and
    forget the recorded extra timings; returns the path."""
    path = Path(out) / TIMINGS_FILE.format(study=study)
    try:
        write_csv(timings_frame(run), path, index=False, float_format="%.6g")
    finally:
        _EXTRA_TIMINGS.clear()
    return path


# --------------------------------------------------------------------------------- studies
def _studies_dir() -> Path:
    return package_data_dir("studies")


def available_studies() -> dict[str, str]:
    """Study names and their one-line descriptions."""
    out = {}
    for path in sorted(_studies_dir().glob("*.toml")):
        with open(path, "rb") as fh:
            out[path.stem] = tomllib.load(fh).get("description", "")
    return out


def available_reports() -> dict[str, str]:
    """Study names and the report file each writes (its definition's ``report``, default
    REPORT.md)."""
    out = {}
    for path in sorted(_studies_dir().glob("*.toml")):
        with open(path, "rb") as fh:
            out[path.stem] = str(tomllib.load(fh).get("report", "REPORT.md"))
    return out


@dataclass
class Study:
    """A study: its definition (TOML data) and its report script."""

    name: str
    definition: dict
    script_path: Path
    _script: Any = field(default=None, init=False, repr=False, compare=False)

    def script(self):
        """The report script as a module (loaded once)."""
        if self._script is None:
            spec = importlib.util.spec_from_file_location(f"flm_exu_study_{self.name}",
                                                          self.script_path)
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
            self._script = module
        return self._script

    def report_models(self) -> tuple[str, ...]:
        """The models the report cannot do without (the script's ``REPORT_MODELS``, empty if
        it draws whatever models were run): a run restricted to other models is refused
        before any case runs."""
        return tuple(getattr(self.script(), "REPORT_MODELS", ()))

    def check_models(self, models: Iterable[str] | None) -> None:
        """Raise :class:`StudyError` if ``models`` (None: all) lacks a model the report
        needs; the message names them."""
        if models is None:
            return
        models = list(models)
        missing = [m for m in self.report_models() if m not in models]
        if missing:
            needed = self.report_models()
            raise StudyError(
                f"the {self.name} study's report needs the model{'s' if len(needed) > 1 else ''}"
                f" {', '.join(needed)}, and the models asked for ({', '.join(models) or 'none'})"
                f" lack {', '.join(missing)}: add {'them' if len(missing) > 1 else 'it'}, or "
                "run all models")

    def cases(self, coarse: bool = False, models: Iterable[str] | None = None) -> list[Case]:
        """Expand the definition's groups into cases.

        ``coarse`` applies the definition's ``[coarse]`` table (cheaper settings and shorter
        sweeps) for CI. A ``[checks]`` table (per model, like ``[settings]``) holds validity
        settings merged into every case of that model, apart from the numerical settings
        a report may reuse (e.g. for natural frequencies). ``models`` restricts the cases to
        these registry names (each once; see :meth:`report_models` for those the report
        needs).
        """
        d = self.definition
        # each model once, in the order given ("amm,amm" is amm)
        all_models = list(dict.fromkeys(models)) if models is not None else list(MODELS)
        coarse_table = d.get("coarse", {}) if coarse else {}
        expected = self.expected_failures()        # checked, before any case is made
        out = []
        for group in d.get("groups", []):
            name = group["name"]
            over = coarse_table.get("groups", {}).get(name, {})
            group = {**group, **over}
            chosen = group.get("models", "all")
            chosen = all_models if chosen == "all" else [m for m in chosen if m in all_models]
            presets = group.get("presets", [group.get("preset", d.get("preset", "paper_table1"))])
            drive = drive_from_dict(group.get("drive", d.get("drive", {"type": "BangBang"})))
            t_end = float(group.get("t_end", d.get("t_end", 1.0)))
            vary = group.get("vary", {})
            vary_settings = group.get("vary_settings", {})
            for preset, model in itertools.product(presets, chosen):
                base = LinkParams.from_preset(preset).replace(**group.get("params", {}))
                settings = {**d.get("checks", {}).get(model, {}),
                            **d.get("settings", {}).get(model, {}),
                            **coarse_table.get("settings", {}).get(model, {}),
                            **group.get("settings", {}).get(model, {})}
                own_vary = vary_settings.get(model, {}) if vary_settings else {}
                names = list(vary) + list(own_vary)
                grids = [vary[k] for k in vary] + [own_vary[k] for k in own_vary]
                for values in itertools.product(*grids) if names else [()]:
                    changes = dict(zip(names, values))
                    params = base.replace(**{k: v for k, v in changes.items() if k in vary})
                    case_settings = {**settings,
                                     **{k: v for k, v in changes.items() if k in own_vary}}
                    tags = (("preset", preset),) if len(presets) > 1 else ()
                    tags += tuple(changes.items())
                    out.append(Case(model=model, params=params, drive=drive, t_end=t_end,
                                    settings=case_settings, group=name, tags=tags,
                                    expected_failure=self._expected_failure(
                                        expected, name, model, dict(tags))))
        return out

    def expected_failures(self) -> list[dict]:
        """The definition's ``[[expected_failures]]``, checked: each a table of ``groups``
        (names or shell patterns, e.g. "kane_models_*"), optional ``models`` (default all),
        optional ``tags`` (values a case's tags must have, e.g. ``{ geometric_stiffening =
        false }``), the ``check`` expected to fail the run (a name of
        :data:`flm_exu.checks.validity.CHECK_NAMES`) and ``why`` (for the reader). Raises
        :class:`StudyError` naming the entry and the field for anything else."""
        entries = self.definition.get("expected_failures", [])
        where = f"studies/{self.name}.toml [[expected_failures]]"
        if not isinstance(entries, list):
            raise StudyError(f"{where}: must be an array of tables")
        known = {"groups", "models", "tags", "check", "why"}
        for i, entry in enumerate(entries, 1):
            at = f"{where} entry {i}"
            if not isinstance(entry, dict):
                raise StudyError(f"{at}: must be a table")
            unknown = sorted(set(entry) - known)
            if unknown:
                raise StudyError(f"{at}: unknown field(s) {', '.join(unknown)}; valid: "
                                 f"{', '.join(sorted(known))}")
            groups = entry.get("groups")
            if (not isinstance(groups, list) or not groups
                    or not all(isinstance(g, str) and g for g in groups)):
                raise StudyError(f"{at}: groups must be a non-empty list of group names or "
                                 "patterns")
            models = entry.get("models", list(MODELS))
            if not isinstance(models, list) or any(m not in MODELS for m in models):
                raise StudyError(f"{at}: models must be a list of {', '.join(MODELS)}, got "
                                 f"{models!r}")
            if not isinstance(entry.get("tags", {}), dict):
                raise StudyError(f"{at}: tags must be a table of tag values")
            if entry.get("check") not in CHECK_NAMES:
                raise StudyError(f"{at}: check {entry.get('check')!r} is not a check's "
                                 f"name; valid: {', '.join(CHECK_NAMES)}")
        return entries

    @staticmethod
    def _expected_failure(entries: list, group: str, model: str, tags: dict) -> str:
        """The check ``entries`` (:meth:`expected_failures`) expect to fail the case of
        ``group``, ``model`` and ``tags`` ("" if none)."""
        import fnmatch

        for entry in entries:
            if (any(fnmatch.fnmatchcase(group, g) for g in entry["groups"])
                    and model in entry.get("models", list(MODELS))
                    and all(k in tags and tags[k] == v
                            for k, v in entry.get("tags", {}).items())):
                return entry["check"]
        return ""

    def report(self, run: RunReport, out_dir: Path, coarse: bool = False) -> list[Path]:
        """Run the study's script: figures, CSV and REPORT.md into ``out_dir``.

        Raises :class:`StudyError` (before drawing anything) if the run lacks a model the
        report needs (:meth:`report_models`)."""
        self.check_models(dict.fromkeys(case.model for case in run.cases))
        return self.script().report(self, run, Path(out_dir), coarse=coarse)


_STUDY_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_\-]*")


def load_study(name: str) -> Study:
    """The shipped study ``NAME``: its definition ``NAME.toml`` and script ``NAME.py`` in the
    package's studies folder.

    A name is a name: one with a path in it (``../x/s``) is refused, since loading a study
    runs its script. A study of your own is loaded with :func:`load_study_file`, which says
    so explicitly.
    """
    if not isinstance(name, str) or not _STUDY_NAME.fullmatch(name) \
            or name not in available_studies():
        raise ValueError(f"unknown study {name!r}; available studies: "
                         f"{', '.join(available_studies()) or 'none'} (a study of your own: "
                         f"flm_exu.study.load_study_file(path))")
    return load_study_file(_studies_dir() / f"{name}.toml")


def load_study_file(path: str | os.PathLike) -> Study:
    """A study from a definition file of your own, ``path`` (``.toml``), and the script of the
    same name beside it (``.py``), which is executed when the study runs: load only studies
    you trust."""
    path = Path(path)
    if path.suffix != ".toml" or not path.is_file():
        raise ValueError(f"study definition {str(path)!r}: not an existing .toml file")
    try:
        with open(path, "rb") as fh:
            definition = tomllib.load(fh)
    except (tomllib.TOMLDecodeError, RecursionError, UnicodeDecodeError) as exc:
        raise ValueError(f"study definition {str(path)!r}: not a valid TOML file "
                         f"({type(exc).__name__})") from None
    script = path.with_suffix(".py")
    if not script.is_file():
        raise ValueError(f"study {path.stem!r} has no script {script.name} beside its "
                         f"definition")
    return Study(name=path.stem, definition=definition, script_path=script)


def markdown_table(frame, floatfmt: str = ".4g", index: bool = False) -> str:
    """A pandas DataFrame as a markdown table for the studies' reports (pandas' own
    ``to_markdown`` needs the optional tabulate); pipes in cells are escaped."""
    import numpy as np

    frame = frame.reset_index() if index else frame
    cell = lambda v: (format(v, floatfmt) if isinstance(v, (float, np.floating))  # noqa: E731
                      else str(v).replace("|", "\\|"))
    head = "| " + " | ".join(cell(c) for c in frame.columns) + " |"
    rule = "|" + "|".join("---" for _ in frame.columns) + "|"
    rows = ["| " + " | ".join(cell(v) for v in row) + " |"
            for row in frame.itertuples(index=False)]
    return "\n".join([head, rule, *rows])
