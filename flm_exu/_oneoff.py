"""One-off costs within a run: time a second identical run in the same process (or with the
same caches) does not pay, kept apart from the run's own ``wall_time``.

Three kinds, counted into one per-process total [s], nested ones once (the outermost
counts: numba imports modules while it compiles, a basis build imports the FE code):

- numba compiling a kernel or loading it from numba's disk cache: a listener on numba's
  ``numba:compiler_lock`` event, installed by :func:`watch_numba` when the first module that
  compiles kernels is imported (so nothing imports numba for a model that does not use it);
- a module imported for the first time during a run (scipy.optimize on the first frequency
  equation, Exudyn's FE code on the first basis: up to a second or two): a finder first on
  ``sys.meta_path`` (:func:`watch_imports`) that times the loading of modules not yet loaded,
  and costs nothing for those already loaded;
- a model's own one-off work, inside :func:`counted` (a CMS mode basis built for the run).

A model takes :func:`mark` as it starts and :func:`split` at its end: ``setup_time`` is what
the total grew by meanwhile, and it is taken out of ``wall_time``.
"""

from __future__ import annotations

import importlib.machinery
import sys
import threading
import time
from contextlib import contextmanager

__all__ = ["counted", "mark", "split", "total", "watch_imports", "watch_numba"]

_total = [0.0]          # [s] one-off time of this process so far
_depth = [0]            # nesting of the one-off work being timed now
_start = [0.0]
_numba_watched = [False]


def _enter() -> None:
    if threading.current_thread() is not threading.main_thread():
        return
    if _depth[0] == 0:
        _start[0] = time.perf_counter()
    _depth[0] += 1


def _exit() -> None:
    if threading.current_thread() is not threading.main_thread() or _depth[0] == 0:
        return
    _depth[0] -= 1
    if _depth[0] == 0:
        _total[0] += time.perf_counter() - _start[0]


def total() -> float:
    """One-off time of this process so far [s]."""
    return _total[0]


@contextmanager
def counted():
    """Count the time of the block as one-off work (e.g. a mode basis built)."""
    _enter()
    try:
        yield
    finally:
        _exit()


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
    the time its global compiler lock is held."""
    if _numba_watched[0]:
        return
    try:
        from numba.core import event
    except ImportError:               # pragma: no cover - numba is a dependency
        return

    class _Listener(event.Listener):
        def on_start(self, ev):
            _enter()

        def on_end(self, ev):
            _exit()

    event.register("numba:compiler_lock", _Listener())
    _numba_watched[0] = True


#: the loaders whose ``exec_module`` is timed: files on disk (source, bytecode, extension
#: modules); built-in and frozen modules load in microseconds
_TIMED_LOADERS = (importlib.machinery.SourceFileLoader,
                  importlib.machinery.SourcelessFileLoader,
                  importlib.machinery.ExtensionFileLoader)


class _ImportTimer:
    """A meta-path finder that finds nothing itself: it asks the finders after it, as the
    import system would, and times the loading of what they found."""

    def find_spec(self, name, path, target=None):
        for finder in list(sys.meta_path):
            if finder is self or isinstance(finder, _ImportTimer):
                continue
            find = getattr(finder, "find_spec", None)
            if find is None:
                continue
            spec = find(name, path, target)
            if spec is not None:
                break
        else:
            return None
        loader = spec.loader
        if isinstance(loader, _TIMED_LOADERS) and "exec_module" not in vars(loader):
            original = loader.exec_module

            def exec_module(module, _original=original):
                _enter()
                try:
                    return _original(module)
                finally:
                    _exit()

            loader.exec_module = exec_module
        return spec

    def invalidate_caches(self):
        pass


def watch_imports() -> None:
    """Count the loading of modules not loaded yet from now on in this process."""
    if not any(isinstance(f, _ImportTimer) for f in sys.meta_path):
        sys.meta_path.insert(0, _ImportTimer())


watch_imports()
