"""The study runner's errors: what the command line reports in one line, and how a run
stopped by a signal is told apart."""

from __future__ import annotations

import signal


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


class SchedulerLost(StudyError):
    """The Dask scheduler went away during a run: the finished results are kept (cached),
    the report is not drawn from a partial run, and the CLI exits with status 4."""

