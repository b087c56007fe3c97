"""What a run did (:class:`RunReport`: results, failures expected or not, the summary), the
run times a study writes (``timings_STUDY.csv``), and the report phase's progress lines."""

from __future__ import annotations

import os
import re
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from .._files import write_csv
from ..results import SimulationResult
from .cases import Case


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
    when = re.search(r"from t = ([0-9.eE+-]+) s on", message) or re.search(
        r"at t = ([0-9.eE+-]+) s", message)
    what = "the solver failed" if check == "solver" else f"its {check} check failed"
    return what + (f" from t = {when.group(1)} s" if when else "")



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

