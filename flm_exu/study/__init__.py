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

Modules, each importing only those above it:

- :mod:`.errors`: StudyError, StudyInterrupted, SchedulerLost;
- :mod:`.cases`: Case (its key and payload), the drive check, running one case;
- :mod:`.cache`: ResultCache;
- :mod:`.summary`: RunReport (expected failures, summary), timings CSV, report progress;
- :mod:`.cores`: usable and idle cores;
- :mod:`.workers`: the worker process, its death with the parent, stopping workers;
- :mod:`.preparations`: the models' one-off preparations, in groups;
- :mod:`.scheduler`: AdaptiveScheduler (the default) and PoolScheduler (``jobs=N``);
- :mod:`.distributed`: running on a Dask cluster;
- :mod:`.runner`: run_cases;
- :mod:`.definitions`: Study (TOML and report script), load_study, markdown_table.

A test or benchmark that replaces a name (``monkeypatch``) replaces it in the module that
looks it up (e.g. ``flm_exu.study.scheduler._WORKER_PAYS``, ``flm_exu.study.cases.simulate``),
not here.
"""

from __future__ import annotations

# Also here: private names other code imports from the package, the drive check (tests),
# SIGTERM handling (the CLI) and the parent-death signal (the paper report's drawing process).
# results and CMS bases share one folder, by one rule; the report scripts write with these
from .._files import default_cache_dir, write_csv, write_text
from .cache import ResultCache
from .cases import Case, _check_drive  # noqa: F401
from .cores import usable_cores
from .definitions import (Study, available_reports, available_studies,  # noqa: F401
                          load_study, load_study_file, markdown_table)
from .errors import SchedulerLost, StudyError, StudyInterrupted
from .summary import (TIMINGS_FILE, RunReport,  # noqa: F401
                     record_result_timing, record_timing,
                     report_progress, report_step, timings_frame, write_timings)
from .runner import _sigterm_raises, run_cases  # noqa: F401
from .workers import _parent_death_signal  # noqa: F401

__all__ = ["Case", "ResultCache", "RunReport", "run_cases", "Study", "load_study",
           "load_study_file",
           "available_studies", "default_cache_dir", "usable_cores", "StudyError",
           "SchedulerLost",
           "StudyInterrupted", "markdown_table", "report_progress", "report_step",
           "record_timing", "record_result_timing", "timings_frame", "write_timings",
           "write_csv", "write_text"]
