"""How many cores a run may use (:func:`usable_cores`), and how many of them nobody else
uses now (:func:`_idle_cores`, for the adaptive scheduler's worker rule)."""

from __future__ import annotations

import math
import os


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity where the system tells it)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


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


#: fewest clock ticks (all CPUs) between ``since`` and now for the sample to count
_MIN_TICKS = 50


def _idle_cores(cores: int, since: tuple[int, int] | None) -> int:
    """Cores besides this process's own that nobody uses now, at most cores - 1.

    ``since`` is the :func:`_cpu_sample` taken when the current :func:`run_cases` started
    (None where there is none).

    On Linux by what the CPUs did since the run started (``/proc/stat``, about a second of
    imports, cache look-ups and preparations, while this process kept one core busy):
    ``floor(idle share x cores + 0.25)``, so a core counts as idle when at least 3/4 of it
    was. Otherwise (or over fewer than ``_MIN_TICKS`` ticks) by the 1-minute load average
    (which may count this process too): ``floor(cores - load - 0.5)``; a machine with one
    other busy process (load 1.3 on 2 cores) has none. The load average lags by a minute: on
    a machine that has just become idle (load 0.6-1 after a finished run) it finds no idle
    core, the sample does."""
    now, start = _cpu_sample(), since
    if now is not None and start is not None and now[1] - start[1] >= _MIN_TICKS:
        share = (now[0] - start[0]) / (now[1] - start[1])
        return max(0, min(cores - 1, math.floor(share * cores + 0.25)))
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):      # not on this system: assume idle
        return cores - 1
    return max(0, min(cores - 1, math.floor(cores - load - 0.5)))
