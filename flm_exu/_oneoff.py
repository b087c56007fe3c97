"""One-off costs within a run: time a second identical run in the same process (or with the
same caches) does not pay, kept apart from the run's own ``wall_time``.

Two kinds, both added to one per-process total [s]: numba compiling a kernel or loading it
from numba's disk cache (measured by a listener on numba's ``numba:compiler_lock`` event,
installed by :func:`watch_numba` when the first module that compiles kernels is imported, so
nothing imports numba for a model that does not use it), and a model's own one-off work
(:func:`add`: a CMS mode basis built for the run). A model takes :func:`mark` as it starts
and :func:`split` at its end: ``setup_time`` is what the total grew by meanwhile, and it is
taken out of ``wall_time``.
"""

from __future__ import annotations

import time

__all__ = ["add", "mark", "split", "total", "watch_numba"]

_total = [0.0]          # [s] one-off time of this process so far
_watching = [False]


def total() -> float:
    """One-off time of this process so far [s]."""
    return _total[0]


def add(seconds: float) -> None:
    """Count ``seconds`` of a model's own one-off work (e.g. a mode basis built)."""
    if seconds > 0:
        _total[0] += float(seconds)


def mark() -> float:
    """The total now, for :func:`split` at the end of the run."""
    return _total[0]


def split(result, since: float):
    """Set ``result.setup_time`` to the one-off time since ``since`` (a :func:`mark`) and
    take it out of ``result.wall_time``; returns the result."""
    setup = max(0.0, _total[0] - since)
    result.setup_time = setup
    result.wall_time = max(0.0, float(result.wall_time) - setup)
    return result


def watch_numba() -> None:
    """Count numba's compilations (and its disk-cache loads) from now on in this process:
    the time its global compiler lock is held, outermost acquisitions only."""
    if _watching[0]:
        return
    try:
        from numba.core import event
    except ImportError:               # pragma: no cover - numba is a dependency
        return

    class _Listener(event.Listener):
        def __init__(self):
            self.depth, self.start = 0, 0.0

        def on_start(self, ev):
            if self.depth == 0:
                self.start = time.perf_counter()
            self.depth += 1

        def on_end(self, ev):
            self.depth -= 1
            if self.depth == 0:
                _total[0] += time.perf_counter() - self.start

    event.register("numba:compiler_lock", _Listener())
    _watching[0] = True
