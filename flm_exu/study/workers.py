"""The runner's worker processes (:class:`_Worker`, the process's :func:`_worker_main`) and
how they are stopped.

Not concurrent.futures.ProcessPoolExecutor: one dead worker breaks its whole pool
(BrokenProcessPool) without saying which case it ran, and its workers outlive a killed
parent. Here each worker has its own pipe and runs one case at a time, so a death is
pinned on exactly one case; workers die with the parent (PR_SET_PDEATHSIG on Linux, and a
thread that watches the parent everywhere).
"""

from __future__ import annotations

import ctypes
import logging
import multiprocessing
import multiprocessing.connection
import os
import signal
import sys
import threading
import time

from .cases import Case, _run_one

_log = logging.getLogger(__package__)      # one logger for the study runner: flm_exu.study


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

